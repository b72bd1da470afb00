//! Worker poses: 17 joints in Human3.6M order, from real motion capture (CMU subject 131,
//! converted from BVH and shipped in `assets/mocap/`) or from simple procedural actions
//! (standing, walking, bending, reaching, lifting). Poses are in a body frame: x forward,
//! y left, z up, metres, pelvis above the origin.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::sync::OnceLock;

/// Human3.6M's 17 joints, in order.
pub use schemas::skeleton::H36M_JOINTS as JOINTS;

/// Bones (parent, child) for drawing.
pub const BONES: [(usize, usize); 16] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (0, 4),
    (4, 5),
    (5, 6),
    (0, 7),
    (7, 8),
    (8, 9),
    (9, 10),
    (8, 11),
    (11, 12),
    (12, 13),
    (8, 14),
    (14, 15),
    (15, 16),
];

pub type Pose = [[f64; 3]; 17];

/// A motion-capture clip resampled to a fixed rate.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Clip {
    pub name: String,
    pub source: String,
    pub fps: f64,
    pub frames: Vec<Pose>,
}

const CLIP_FILES: &[&str] = &[
    include_str!("../assets/mocap/131_01.json"),
    include_str!("../assets/mocap/131_02.json"),
    include_str!("../assets/mocap/131_03.json"),
];

fn clips() -> &'static Vec<Clip> {
    static CLIPS: OnceLock<Vec<Clip>> = OnceLock::new();
    // The shipped clips are part of the binary; a parse failure is a build defect that the
    // tests catch, so it leaves the list empty rather than failing at run time.
    CLIPS.get_or_init(|| {
        CLIP_FILES
            .iter()
            .filter_map(|t| serde_json::from_str(t).ok())
            .collect()
    })
}

pub fn clip_names() -> Vec<&'static str> {
    clips().iter().map(|c| c.name.as_str()).collect()
}

pub fn has_clip(name: &str) -> bool {
    clips().iter().any(|c| c.name == name)
}

/// The pose of `action` at `t` seconds after the action started.
pub fn pose_at(action: &str, t: f64) -> Pose {
    if let Some(name) = action.strip_prefix("mocap:") {
        if let Some(c) = clips().iter().find(|c| c.name == name) {
            let i = ((t * c.fps).floor() as usize) % c.frames.len().max(1);
            return c.frames[i];
        }
    }
    procedural(action, t)
}

struct Angles {
    spine_pitch: f64,
    hip: [f64; 2],
    knee: [f64; 2],
    shoulder: [f64; 2],
    elbow: [f64; 2],
    drop: f64,
}

/// Procedural actions on a body of Human3.6M-like proportions (1.72 m tall).
fn procedural(action: &str, t: f64) -> Pose {
    let cyc = |period: f64| 0.5 - 0.5 * (2.0 * PI * t / period).cos();
    let a = match action {
        "walk" => {
            let s = (2.0 * PI * 0.9 * t).sin();
            Angles {
                spine_pitch: 0.05,
                hip: [0.45 * s, -0.45 * s],
                knee: [0.6 * (s.max(0.0)), 0.6 * ((-s).max(0.0))],
                shoulder: [-0.35 * s, 0.35 * s],
                elbow: [0.3, 0.3],
                drop: 0.02 * (2.0 * s).abs(),
            }
        }
        "bend" => {
            let k = cyc(4.0);
            Angles {
                spine_pitch: 1.2 * k,
                hip: [0.0, 0.0],
                knee: [0.15 * k, 0.15 * k],
                shoulder: [0.9 * k, 0.9 * k],
                elbow: [0.2, 0.2],
                drop: 0.03 * k,
            }
        }
        "reach" => {
            let k = cyc(3.0);
            Angles {
                spine_pitch: 0.2 * k,
                hip: [0.0, 0.0],
                knee: [0.0, 0.0],
                shoulder: [0.2, 1.6 * k],
                elbow: [0.2, 0.4 * (1.0 - k)],
                drop: 0.0,
            }
        }
        "lift" => {
            let k = cyc(5.0);
            Angles {
                spine_pitch: 0.6 * k,
                hip: [1.0 * k, 1.0 * k],
                knee: [1.5 * k, 1.5 * k],
                shoulder: [0.8 * k, 0.8 * k],
                elbow: [0.3, 0.3],
                drop: 0.3 * k,
            }
        }
        _ => {
            let sway = 0.02 * (2.0 * PI * 0.25 * t).sin();
            Angles {
                spine_pitch: sway,
                hip: [0.0, 0.0],
                knee: [0.0, 0.0],
                shoulder: [0.1, 0.1],
                elbow: [0.15, 0.15],
                drop: 0.0,
            }
        }
    };
    build(&a)
}

/// Forward kinematics of the procedural body: angles are flexions (radians) in the
/// sagittal plane, positive forward.
fn build(a: &Angles) -> Pose {
    let pelvis_h = 0.95 - a.drop;
    let mut p = [[0.0; 3]; 17];
    p[0] = [0.0, 0.0, pelvis_h];
    // Legs: 0 = right (y < 0), 1 = left.
    for (side, (hip_i, knee_i, ankle_i, y)) in [(1usize, 2usize, 3usize, -0.13), (4, 5, 6, 0.13)]
        .into_iter()
        .enumerate()
    {
        let hip = [0.0, y, pelvis_h];
        let th = a.hip[side];
        let knee = [hip[0] + 0.45 * th.sin(), y, hip[2] - 0.45 * th.cos()];
        let tk = th - a.knee[side];
        let ankle = [knee[0] + 0.43 * tk.sin(), y, knee[2] - 0.43 * tk.cos()];
        p[hip_i] = hip;
        p[knee_i] = knee;
        p[ankle_i] = ankle;
    }
    // Spine chain pitched forward about the pelvis.
    let (s, c) = a.spine_pitch.sin_cos();
    let up = |d: f64| [d * s, 0.0, pelvis_h + d * c];
    p[7] = up(0.23);
    p[8] = up(0.48);
    p[9] = up(0.58);
    p[10] = up(0.76);
    // Arms hang from the shoulders, flexed forward by the shoulder angle (relative to the trunk).
    for (side, (sh_i, el_i, wr_i, y)) in [
        (0usize, (14usize, 15usize, 16usize, -0.18)),
        (1, (11, 12, 13, 0.18)),
    ] {
        let base = up(0.46);
        let sh = [base[0], y, base[2]];
        let ang = a.spine_pitch + PI - a.shoulder[side];
        let el = [sh[0] - 0.28 * ang.sin(), y, sh[2] + 0.28 * ang.cos()];
        let ang2 = ang - a.elbow[side];
        let wr = [el[0] - 0.25 * ang2.sin(), y, el[2] + 0.25 * ang2.cos()];
        p[sh_i] = sh;
        p[el_i] = el;
        p[wr_i] = wr;
    }
    p
}

/// Errors converting BVH.
#[derive(Debug, thiserror::Error)]
#[error("BVH: {0}")]
pub struct BvhError(pub String);

struct BvhJoint {
    name: String,
    parent: Option<usize>,
    offset: [f64; 3],
    channels: Vec<String>,
}

/// Converts a CMU BVH file (metre-scaled, Y up) into a clip of Human3.6M joints (Z up),
/// resampled to `fps`, with the pelvis kept above the origin and the body facing +x.
pub fn bvh_to_clip(name: &str, source: &str, text: &str, fps: f64) -> Result<Clip, BvhError> {
    let BvhParse {
        joints,
        frames,
        frame_time,
        head_top,
    } = parse_bvh(text)?;
    let idx = |n: &str| {
        joints
            .iter()
            .position(|j| j.name == n)
            .ok_or_else(|| BvhError(format!("no joint {n}")))
    };
    // Human3.6M joint -> (BVH joint, or the end site of this joint for the head top).
    let map = [
        "Hips",
        "RightHip",
        "RightKnee",
        "RightAnkle",
        "LeftHip",
        "LeftKnee",
        "LeftAnkle",
        "Chest",
        "lowerneck",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftElbow",
        "LeftWrist",
        "RightShoulder",
        "RightElbow",
        "RightWrist",
    ];
    let ids: Vec<usize> = map.iter().map(|n| idx(n)).collect::<Result<_, _>>()?;
    let step = ((1.0 / fps) / frame_time).round().max(1.0) as usize;
    let mut out = Vec::new();
    for f in frames.iter().step_by(step) {
        let world = forward_kinematics(&joints, f, head_top)?;
        let mut pose = [[0.0; 3]; 17];
        for (k, &j) in ids.iter().enumerate() {
            let w = if k == 10 {
                world.head_top
            } else {
                world.positions[j]
            };
            // BVH (x, y up, z) -> (x, -z, y): a rotation, keeping handedness.
            pose[k] = [w[0], -w[2], w[1]];
        }
        out.push(pose);
    }
    face_forward(&mut out);
    Ok(Clip {
        name: name.into(),
        source: source.into(),
        fps,
        frames: out,
    })
}

/// Moves the pelvis above the origin and turns the body to face +x (its mean facing
/// over the clip, from the hips' left-right axis).
fn face_forward(frames: &mut [Pose]) {
    let (mut fx, mut fy) = (0.0, 0.0);
    for p in frames.iter() {
        let l = [p[4][0] - p[1][0], p[4][1] - p[1][1]];
        // Forward = left-axis rotated -90 degrees.
        fx += l[1];
        fy -= l[0];
    }
    let yaw = fy.atan2(fx);
    let (s, c) = (-yaw).sin_cos();
    for p in frames.iter_mut() {
        let (px, py) = (p[0][0], p[0][1]);
        for j in p.iter_mut() {
            let (x, y) = (j[0] - px, j[1] - py);
            *j = [c * x - s * y, s * x + c * y, j[2]];
        }
    }
    // Feet on the ground: the lowest ankle over the clip rests at ankle height.
    let min_z = frames
        .iter()
        .flat_map(|p| [p[3][2], p[6][2]])
        .fold(f64::INFINITY, f64::min);
    if min_z.is_finite() {
        for p in frames.iter_mut() {
            for j in p.iter_mut() {
                j[2] += 0.08 - min_z;
                for v in j.iter_mut() {
                    *v = (*v * 1e4).round() / 1e4;
                }
            }
        }
    }
}

struct BvhParse {
    joints: Vec<BvhJoint>,
    frames: Vec<Vec<f64>>,
    frame_time: f64,
    /// The head joint and the offset of its end site: the top of the head.
    head_top: Option<(usize, [f64; 3])>,
}

fn parse_bvh(text: &str) -> Result<BvhParse, BvhError> {
    let mut joints: Vec<BvhJoint> = Vec::new();
    let mut stack: Vec<Option<usize>> = Vec::new();
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let mut pending_end = false;
    let mut end_offsets: Vec<(usize, [f64; 3])> = Vec::new();
    for line in lines.by_ref() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("ROOT") | Some("JOINT") => {
                let name = w
                    .next()
                    .ok_or_else(|| BvhError("joint without a name".into()))?
                    .to_string();
                let parent = stack.iter().rev().flatten().next().copied();
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset: [0.0; 3],
                    channels: Vec::new(),
                });
            }
            Some("End") => pending_end = true,
            Some("{") => {
                if pending_end {
                    stack.push(None);
                } else {
                    stack.push(Some(joints.len() - 1));
                }
            }
            Some("}") => {
                if let Some(None) = stack.pop() {
                    pending_end = false;
                }
            }
            Some("OFFSET") => {
                let v: Vec<f64> = w
                    .map(|x| {
                        x.parse()
                            .map_err(|_| BvhError(format!("bad OFFSET {line}")))
                    })
                    .collect::<Result<_, _>>()?;
                let off = [
                    *v.first().unwrap_or(&0.0),
                    *v.get(1).unwrap_or(&0.0),
                    *v.get(2).unwrap_or(&0.0),
                ];
                if pending_end {
                    let owner = stack
                        .iter()
                        .rev()
                        .flatten()
                        .next()
                        .copied()
                        .ok_or_else(|| BvhError("end site outside a joint".into()))?;
                    end_offsets.push((owner, off));
                } else if let Some(j) = joints.last_mut() {
                    j.offset = off;
                }
            }
            Some("CHANNELS") => {
                if let Some(j) = joints.last_mut() {
                    j.channels = w.skip(1).map(str::to_string).collect();
                }
            }
            Some("MOTION") => break,
            _ => {}
        }
    }
    let mut frame_time = 1.0 / 120.0;
    let mut frames = Vec::new();
    let total: usize = joints.iter().map(|j| j.channels.len()).sum();
    for line in lines {
        if let Some(v) = line.strip_prefix("Frame Time:") {
            frame_time = v
                .trim()
                .parse()
                .map_err(|_| BvhError("bad Frame Time".into()))?;
        } else if line.starts_with("Frames:") {
        } else {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|x| x.parse().map_err(|_| BvhError("bad motion value".into())))
                .collect::<Result<_, _>>()?;
            if v.len() != total {
                return Err(BvhError(format!(
                    "motion row has {} values, the hierarchy {total}",
                    v.len()
                )));
            }
            frames.push(v);
        }
    }
    let head = joints.iter().position(|j| j.name == "Head");
    let head_top = head.and_then(|h| {
        end_offsets
            .iter()
            .find(|(o, _)| *o == h)
            .map(|(_, off)| (h, *off))
    });
    Ok(BvhParse {
        joints,
        frames,
        frame_time,
        head_top,
    })
}

struct World {
    positions: Vec<[f64; 3]>,
    head_top: [f64; 3],
}

fn rot_axis(axis: char, deg: f64) -> [[f64; 3]; 3] {
    let (s, c) = deg.to_radians().sin_cos();
    match axis {
        'X' => [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
        'Y' => [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        _ => [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
    }
}

fn forward_kinematics(
    joints: &[BvhJoint],
    frame: &[f64],
    head_end: Option<(usize, [f64; 3])>,
) -> Result<World, BvhError> {
    use crate::geometry::{apply, mul};
    let mut rots: Vec<[[f64; 3]; 3]> = Vec::with_capacity(joints.len());
    let mut pos: Vec<[f64; 3]> = Vec::with_capacity(joints.len());
    let mut k = 0;
    for j in joints {
        let mut local = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut trans = j.offset;
        for ch in &j.channels {
            let v = frame[k];
            k += 1;
            match ch.as_str() {
                "Xposition" => trans[0] += v,
                "Yposition" => trans[1] += v,
                "Zposition" => trans[2] += v,
                r if r.ends_with("rotation") => {
                    local = mul(&local, &rot_axis(r.chars().next().unwrap_or('Z'), v))
                }
                other => return Err(BvhError(format!("unknown channel {other}"))),
            }
        }
        let (r, p) = match j.parent {
            None => (local, trans),
            Some(pi) => {
                let pr = rots[pi];
                let off = apply(&pr, trans);
                (
                    mul(&pr, &local),
                    [
                        pos[pi][0] + off[0],
                        pos[pi][1] + off[1],
                        pos[pi][2] + off[2],
                    ],
                )
            }
        };
        rots.push(r);
        pos.push(p);
    }
    let head_top = head_end.map(|(h, off)| {
        let o = apply(&rots[h], off);
        [pos[h][0] + o[0], pos[h][1] + o[1], pos[h][2] + o[2]]
    });
    let head_top = head_top.unwrap_or_else(|| {
        joints
            .iter()
            .position(|j| j.name == "Head")
            .map(|h| pos[h])
            .unwrap_or([0.0; 3])
    });
    Ok(World {
        positions: pos,
        head_top,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bone(p: &Pose, a: usize, b: usize) -> f64 {
        ((p[a][0] - p[b][0]).powi(2) + (p[a][1] - p[b][1]).powi(2) + (p[a][2] - p[b][2]).powi(2))
            .sqrt()
    }

    #[test]
    fn shipped_clips_parse_and_have_human_proportions() {
        assert_eq!(clip_names(), vec!["131_01", "131_02", "131_03"]);
        for c in clips() {
            assert!(c.frames.len() > 50, "{}", c.name);
            let p = &c.frames[c.frames.len() / 2];
            let thigh = bone(p, 1, 2);
            assert!((0.3..0.6).contains(&thigh), "{} thigh {thigh}", c.name);
            assert!(
                p[10][2] > 1.2 && p[10][2] < 2.0,
                "{} head height {}",
                c.name,
                p[10][2]
            );
        }
    }

    #[test]
    fn procedural_bones_keep_their_length() {
        for action in ["stand", "walk", "bend", "reach", "lift"] {
            for t in [0.0, 0.7, 1.9, 3.3] {
                let p = pose_at(action, t);
                assert!((bone(&p, 1, 2) - 0.45).abs() < 1e-9, "{action} thigh");
                assert!((bone(&p, 12, 13) - 0.25).abs() < 1e-9, "{action} forearm");
                assert!(p.iter().all(|j| j.iter().all(|v| v.is_finite())));
            }
        }
        // Bending lowers the head.
        assert!(pose_at("bend", 2.0)[10][2] < pose_at("stand", 2.0)[10][2] - 0.3);
    }

    #[test]
    #[ignore = "needs ../shared/data"]
    fn conversion_of_the_shared_bvh_matches_the_shipped_clip() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/cmu_mocap/cmu_bvh_subject131/scaled_131_01.bvh");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (needs the shared data beside the checkout)",
                path.display()
            )
        });
        let c = bvh_to_clip("131_01", "", &text, 30.0).expect("converts");
        let shipped = clips()
            .iter()
            .find(|c| c.name == "131_01")
            .expect("shipped");
        assert_eq!(c.frames.len(), shipped.frames.len());
        assert_eq!(c.frames, shipped.frames);
    }
}
